//! The learner's own validation: greedy multi-start decoding of a set with
//! the current weights, its gap to the references beside the set, and the
//! route of the set's first instance for plots and Foxglove.

use anyhow::Result;
use indicatif::ProgressBar;
use policy::Backend;
use policy::cost_bias::CostBias;
use policy::rollout::Decode;
use problem::data::read_instances;
use proto::v1;
use std::path::PathBuf;
use std::time::Instant;
use training::Learner;

/// The validation set and its reference costs (FILE.ref.jsonl beside it, when there).
pub(super) struct Validation {
    path: PathBuf,
    instances: Vec<problem::Instance>,
    refs: std::collections::HashMap<String, f64>,
}

impl Validation {
    pub(super) fn read(path: &std::path::Path) -> Result<Self> {
        let instances = read_instances(path)?.strict()?;
        let refs = match crate::eval::sibling_refs(path) {
            Some(r) => problem::data::read_references(&r)?
                .strict()?
                .into_iter()
                .map(|x| (x.name, x.cost))
                .collect(),
            None => Default::default(),
        };
        Ok(Validation {
            path: path.to_path_buf(),
            instances,
            refs,
        })
    }

    /// Greedy multi-start decoding of the set with the current weights.
    pub(super) fn run(&self, learner: &Learner) -> v1::EvalResult {
        let m = crate::eval::ModelOptions {
            checkpoint: PathBuf::new(),
            decode: Decode::Greedy,
            augment: false,
            seed: 0,
            chunk: None,
            backend: Backend::Flex,
            coords: Default::default(),
            cost_bias: CostBias::NONE,
        };
        let t = Instant::now();
        let policy = learner.inference_model();
        let recs = crate::eval::solve_with_policy(&policy, &self.instances, &m, &ProgressBar::hidden());
        let n = recs.len().max(1) as f64;
        let gaps: Vec<f64> = recs
            .iter()
            .filter_map(|r| self.refs.get(&r.name).map(|&c| problem::tour::gap_percent(r.cost, c)))
            .collect();
        v1::EvalResult {
            step: learner.step,
            dataset: self.path.display().to_string(),
            decoding: "greedy".into(),
            instances: recs.len() as u32,
            mean_cost: recs.iter().map(|r| r.cost).sum::<f64>() / n,
            mean_gap_percent: if gaps.is_empty() {
                f64::NAN
            } else {
                gaps.iter().sum::<f64>() / gaps.len() as f64
            },
            seconds_per_instance: t.elapsed().as_secs_f64() / n,
            // Always the first instance, so the logged routes compare step to step.
            route: recs.first().map(|r| {
                let inst = &self.instances[0];
                v1::Route {
                    instance: r.name.clone(),
                    coords: inst.coords().iter().flat_map(|c| c.map(f64::from)).collect(),
                    tour: r.tour.iter().map(|&v| v as u32).collect(),
                    cost: r.cost,
                    reference: self.refs.get(&r.name).copied().unwrap_or(f64::NAN),
                }
            }),
        }
    }
}
