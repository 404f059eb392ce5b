//! The learner's optimisation settings (`[optim]` of a run's config):
//! Adam's rate and schedule, the baseline's groups, and self-imitation's
//! weights and where its targets come from.

use serde::{Deserialize, Serialize};

/// Optimisation settings of the learner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OptimConfig {
    /// Adam learning rate (paper: 1e-4), before any milestone.
    pub lr: f64,
    /// Learner steps at which the rate is multiplied by `lr_gamma` (POMO's
    /// step schedule, `MultiStepLR`): the update from step s uses
    /// `lr * lr_gamma^k`, k the number of milestones <= s. Empty: constant.
    /// The rate follows from the step alone, so a resumed run continues the
    /// schedule where it stopped.
    pub lr_milestones: Vec<u64>,
    /// The factor applied at each milestone (POMO: 0.1).
    pub lr_gamma: f64,
    /// Clip the global gradient norm to this value (off by default).
    pub grad_clip_norm: Option<f32>,
    /// Weight trajectories from older weights by min(1, pi/mu) (detached).
    pub importance_weight: bool,
    /// The teacher-forced pass runs on chunks of instances whose queries x
    /// nodes (P x T x N per instance, P counting self-imitation's targets)
    /// stay under this many elements, gradients accumulated: it bounds the
    /// learner's memory (about 320 bytes per element were measured with the
    /// default model). Chunks also hold at most 32 instances (larger ones
    /// were slower), and one runs on each of rayon's threads at a time, so up
    /// to that many are in memory.
    pub chunk_elements: usize,
    /// Train each instance in this many of the unit square's eight symmetries
    /// (1: as drawn), all their rollouts sharing one baseline: Sym-NCO's
    /// symmetric baseline (Kim et al. 2022). A batch's instances then come in
    /// groups of this many, an instance and its copies, and the baseline is
    /// the mean over the group's `symmetries x n` rollouts instead of the
    /// instance's n. Every copy has the same optimum, so a copy whose
    /// rollouts are all worse than its group's is pushed off them even when
    /// its n starts agree with each other (where POMO's baseline gives them
    /// no signal). Only symmetries that keep the generator's distribution
    /// make sense ([`problem::Distribution::symmetries_kept`]).
    pub symmetries: usize,
    /// The advantage of each baseline group's best rollout (its leader) is
    /// multiplied by this (1: POMO as published): Leader Reward (Wang et al.
    /// 2024). Every figure this project is judged by is a best-of-many one
    /// (multi-start greedy, sampling, x8), which the mean reward POMO
    /// maximises does not favour; the leader's advantage is never negative,
    /// so a larger weight pushes harder towards each instance's best tour.
    pub leader_weight: f64,
    /// Weight of a self-imitation term (0: off): the loss adds this times
    /// -mean log pi(tour*), tour* being each instance's shortest tour over
    /// multi-start greedy in all eight symmetries (x8), decoded by the
    /// current weights. The policy is not equivariant, so the eight views
    /// act as an ensemble that finds tours the instance's own view does not
    /// sample (pdp10-cluster: greedy x8 0.057 % where 1280 samples of the
    /// drawn view get 0.688 %); this distils them into that view. It costs
    /// an x8 greedy decode of every instance in every step.
    pub self_imitation: f64,
    /// With [`OptimConfig::self_imitation`] on, tour* is also searched among
    /// this many sampled tours in each of the eight views (0: greedy only).
    /// Once the drawn view's own samples beat its x8 greedy tours
    /// (pdp10-uniform: sample:1280 0.78 %, x8 greedy 1.63 %), greedy targets
    /// teach it nothing better than it has; sampled ones still can. It costs
    /// 8 x this many more decoded tours per instance and step.
    pub imitation_samples: usize,
    /// With [`OptimConfig::self_imitation`] on, improve each target with the
    /// heuristic solver's precedence-preserving local search
    /// ([`problem::solver::local_search`]) before it is imitated. The policy's
    /// best tours are often a few moves from far better ones (pdp10-uniform
    /// at step 17235: x8 and 16-sample targets 0.66 % above the heuristic
    /// solver's tours, 0.03 % after local search; pdp20-uniform 2.6 -> 0.8 %),
    /// so the term teaches what the policy could not find by itself. The
    /// policy still proposes every tour (an improvement operator, as a search
    /// in AlphaZero's policy iteration); the search costs about 1 ms per
    /// instance at pdp20, against the eight views' decoding.
    pub imitation_search: bool,
    /// With [`OptimConfig::imitation_search`], each target also gets this
    /// many rounds of the heuristic solver's ruin and recreate after its
    /// local search ([`problem::solver::HeuristicSolver::improve`]; 0: local
    /// search only). Local search stops at the first tour no single move
    /// improves, which at pdp80 is still several percent above the
    /// heuristic's tours; ruin and recreate rebuilds a few pairs at a time
    /// from the policy's tour and gets closer. It costs about a
    /// millisecond per round at pdp80, per target row (with
    /// [`OptimConfig::imitation_starts`], n rows per instance).
    pub imitation_search_rounds: usize,
    /// Take every target from the exact DP instead of decoding it: for each
    /// pickup start the optimum among the tours that begin there
    /// ([`problem::solver::ExactSolver::solve_each_start`]), and the
    /// instance's optimum for [`OptimConfig::self_imitation`]. Nothing is
    /// decoded or searched for the terms, so it replaces
    /// `imitation_samples` and `imitation_search`. Small classes only: the
    /// DP's states grow as 3^n x n ([`OptimConfig::check_pairs`] refuses
    /// what the exact solver's memory limit refuses), and at pdp20 (n = 10)
    /// it costs milliseconds per instance.
    pub imitation_exact: bool,
    /// Weight of a second self-imitation term (0: off): -mean log pi over
    /// one target per pickup start, for each start the shortest of the same
    /// decoded tours that begins there (each improved by the search with
    /// [`OptimConfig::imitation_search`]). Multi-start greedy is the best of
    /// every start's argmax path, and [`OptimConfig::self_imitation`]'s one
    /// target per instance teaches only the path of one start
    /// (pdp20-uniform at step 19632: greedy 6.10 % where sample:1280 reaches
    /// 1.42 %). Either weight, or both, may be on; the targets' decoding is
    /// shared, this term costs n times their teacher-forced pass and search.
    pub imitation_starts: f64,
    /// Who makes [`OptimConfig::self_imitation`]'s targets. `learner`: it
    /// decodes every instance in the eight views itself (with
    /// `imitation_samples`, `imitation_search` and `imitation_starts` as
    /// above), on the learner's cores. `actors`: each actor takes every
    /// instance's shortest rollout, improves it by local search (and, for
    /// `imitation_heuristic` of them, by the heuristic solver) and sends the
    /// tour with its rollouts, so target making grows with the actor hosts
    /// and the learner only teacher-forces them.
    pub imitation_targets: ImitationTargets,
    /// With `imitation_targets = "actors"`: the share (0 to 1) of each
    /// batch's instances whose target is also solved by the heuristic
    /// solver, the shorter tour kept (0: local search only). The heuristic
    /// costs the actor far more per instance than the search.
    pub imitation_heuristic: f64,
}

/// Where self-imitation's targets are made.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImitationTargets {
    /// The learner decodes them (greedy, or sampled, in all eight views).
    #[default]
    Learner,
    /// The actors make them from their own rollouts with the solvers.
    Actors,
}

impl ImitationTargets {
    pub fn name(self) -> &'static str {
        match self {
            ImitationTargets::Learner => "learner",
            ImitationTargets::Actors => "actors",
        }
    }
}

impl std::fmt::Display for ImitationTargets {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ImitationTargets {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "learner" => Ok(ImitationTargets::Learner),
            "actors" => Ok(ImitationTargets::Actors),
            _ => Err(format!("`{s}`: expected learner or actors")),
        }
    }
}

impl Default for OptimConfig {
    fn default() -> Self {
        OptimConfig {
            lr: 1e-4,
            lr_milestones: Vec::new(),
            lr_gamma: 0.1,
            grad_clip_norm: None,
            importance_weight: true,
            chunk_elements: 1_000_000,
            symmetries: 1,
            leader_weight: 1.0,
            self_imitation: 0.5,
            imitation_samples: 0,
            imitation_search: false,
            imitation_search_rounds: 0,
            imitation_exact: false,
            imitation_starts: 0.0,
            imitation_targets: ImitationTargets::Actors,
            imitation_heuristic: 0.0,
        }
    }
}

impl OptimConfig {
    /// The paper's algorithm alone: POMO's shared-baseline REINFORCE without
    /// this project's self-imitation term (which the default turns on), the
    /// rest at the defaults. What `learner bench` measures against the PyTorch
    /// reference, and the base of tests that check the loss against the paper.
    pub fn pomo() -> Self {
        OptimConfig {
            self_imitation: 0.0,
            imitation_targets: ImitationTargets::Learner,
            ..OptimConfig::default()
        }
    }

    /// Whether actors send imitation targets with their rollouts: the term
    /// is on and they, not the learner, make its targets.
    pub fn actors_make_targets(&self) -> bool {
        self.imitation_targets == ImitationTargets::Actors && self.self_imitation > 0.0
    }

    /// The learning rate of the update that starts at learner step `step`.
    pub fn lr_at(&self, step: u64) -> f64 {
        let passed = self.lr_milestones.iter().filter(|&&m| m <= step).count();
        self.lr * self.lr_gamma.powi(passed as i32)
    }

    /// Refuses a schedule that cannot train, naming the field.
    pub fn check(&self) -> Result<(), String> {
        if self.lr <= 0.0 || !self.lr.is_finite() {
            return Err(format!("optim.lr must be a positive number, not {}", self.lr));
        }
        if self.lr_gamma <= 0.0 || !self.lr_gamma.is_finite() {
            return Err(format!(
                "optim.lr_gamma must be a positive number, not {}",
                self.lr_gamma
            ));
        }
        if !(1..=8).contains(&self.symmetries) {
            return Err(format!(
                "optim.symmetries must be between 1 (none) and 8 (all of the unit square's), not {}",
                self.symmetries
            ));
        }
        if !(self.leader_weight >= 1.0 && self.leader_weight.is_finite()) {
            return Err(format!(
                "optim.leader_weight must be a number >= 1 (1: plain POMO), not {}",
                self.leader_weight
            ));
        }
        if !(self.self_imitation >= 0.0 && self.self_imitation.is_finite()) {
            return Err(format!(
                "optim.self_imitation must be a number >= 0 (0: off), not {}",
                self.self_imitation
            ));
        }
        if !(self.imitation_starts >= 0.0 && self.imitation_starts.is_finite()) {
            return Err(format!(
                "optim.imitation_starts must be a number >= 0 (0: off), not {}",
                self.imitation_starts
            ));
        }
        let imitating = self.self_imitation > 0.0 || self.imitation_starts > 0.0;
        if self.imitation_samples > 0 && !imitating {
            return Err(format!(
                "optim.imitation_samples = {} needs optim.self_imitation or optim.imitation_starts > 0 \
                 (it chooses their targets)",
                self.imitation_samples
            ));
        }
        if self.imitation_search && !imitating {
            return Err(
                "optim.imitation_search = true needs optim.self_imitation or optim.imitation_starts > 0 \
                 (it improves their targets)"
                    .into(),
            );
        }
        if self.imitation_search_rounds > 0 && !self.imitation_search {
            return Err(format!(
                "optim.imitation_search_rounds = {} needs optim.imitation_search = true \
                 (the rounds follow the targets' local search)",
                self.imitation_search_rounds
            ));
        }
        if self.imitation_exact {
            if !imitating {
                return Err(
                    "optim.imitation_exact = true needs optim.self_imitation or optim.imitation_starts > 0 \
                            (it makes their targets)"
                        .into(),
                );
            }
            for (field, on) in [
                ("imitation_samples", self.imitation_samples > 0),
                ("imitation_search", self.imitation_search),
            ] {
                if on {
                    return Err(format!(
                        "optim.imitation_exact = true takes every target from the exact DP, optimal already: \
                         remove optim.{field}, which shapes decoded targets"
                    ));
                }
            }
        }
        if self.imitation_targets == ImitationTargets::Actors {
            for (field, on) in [
                ("imitation_samples", self.imitation_samples > 0),
                ("imitation_search", self.imitation_search),
                ("imitation_search_rounds", self.imitation_search_rounds > 0),
                ("imitation_exact", self.imitation_exact),
                ("imitation_starts", self.imitation_starts > 0.0),
            ] {
                if on {
                    return Err(format!(
                        "optim.{field} shapes the learner's own targets; with optim.imitation_targets = \"actors\" \
                         (the default) the actors make them, always searched: set optim.imitation_targets = \"learner\" \
                         to use it, or remove optim.{field}"
                    ));
                }
            }
        }
        if !(0.0..=1.0).contains(&self.imitation_heuristic) {
            return Err(format!(
                "optim.imitation_heuristic must be a share between 0 and 1, not {}",
                self.imitation_heuristic
            ));
        }
        if self.imitation_heuristic > 0.0 && !self.actors_make_targets() {
            return Err("optim.imitation_heuristic needs optim.imitation_targets = \"actors\" \
                        and optim.self_imitation > 0 (the actors run the heuristic for the term's targets)"
                .into());
        }
        if self.lr_milestones.windows(2).any(|w| w[0] >= w[1]) {
            return Err(format!(
                "optim.lr_milestones must be increasing steps, not {:?}",
                self.lr_milestones
            ));
        }
        Ok(())
    }

    /// Refuses what cannot train on instances of `n_pairs` pairs, naming the
    /// field: [`OptimConfig::imitation_exact`] beyond the exact solver's
    /// memory limit.
    pub fn check_pairs(&self, n_pairs: usize) -> Result<(), String> {
        if self.imitation_exact {
            problem::solver::ExactSolver::default()
                .check(n_pairs)
                .map_err(|e| format!("optim.imitation_exact = true: {e}"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(c: OptimConfig) -> Result<(), String> {
        c.check()
    }

    #[test]
    fn the_actors_targets_are_the_default_and_a_zero_weight_turns_them_off() {
        let d = OptimConfig::default();
        assert_eq!(check(d.clone()), Ok(()));
        assert!(d.actors_make_targets(), "{d:?}");
        let off = OptimConfig {
            self_imitation: 0.0,
            ..d.clone()
        };
        assert_eq!(check(off.clone()), Ok(()));
        assert!(!off.actors_make_targets());
        let learner = OptimConfig {
            imitation_targets: ImitationTargets::Learner,
            ..d
        };
        assert!(!learner.actors_make_targets());
    }

    #[test]
    fn the_actors_targets_refuse_the_learners_own_options() {
        let actors = OptimConfig {
            self_imitation: 0.1,
            imitation_targets: ImitationTargets::Actors,
            ..OptimConfig::default()
        };
        assert_eq!(check(actors.clone()), Ok(()));
        for (field, c) in [
            (
                "imitation_samples",
                OptimConfig {
                    imitation_samples: 4,
                    ..actors.clone()
                },
            ),
            (
                "imitation_search",
                OptimConfig {
                    imitation_search: true,
                    ..actors.clone()
                },
            ),
            (
                "imitation_starts",
                OptimConfig {
                    imitation_starts: 1.0,
                    ..actors.clone()
                },
            ),
        ] {
            let e = check(c.clone()).unwrap_err();
            assert!(e.contains(&format!("remove optim.{field}")), "{e}");
            let learners = OptimConfig {
                imitation_targets: ImitationTargets::Learner,
                ..c
            };
            assert_eq!(check(learners), Ok(()), "{field} with the learner's targets");
        }
        for bad in [-0.5, 1.5, f64::NAN] {
            let e = check(OptimConfig {
                imitation_heuristic: bad,
                ..actors.clone()
            })
            .unwrap_err();
            assert!(e.contains("optim.imitation_heuristic must be a share"), "{e}");
        }
        for no_actor_targets in [
            OptimConfig {
                imitation_targets: ImitationTargets::Learner,
                ..actors.clone()
            },
            OptimConfig {
                self_imitation: 0.0,
                ..actors.clone()
            },
        ] {
            let e = check(OptimConfig {
                imitation_heuristic: 0.5,
                ..no_actor_targets
            })
            .unwrap_err();
            assert!(e.contains("needs optim.imitation_targets = \"actors\""), "{e}");
        }
    }

    #[test]
    fn search_rounds_need_the_search_and_the_learners_targets() {
        let learner = OptimConfig {
            self_imitation: 0.1,
            imitation_targets: ImitationTargets::Learner,
            imitation_search: true,
            imitation_search_rounds: 50,
            ..OptimConfig::default()
        };
        assert_eq!(check(learner.clone()), Ok(()));
        let e = check(OptimConfig {
            imitation_search: false,
            ..learner.clone()
        })
        .unwrap_err();
        assert!(
            e.contains("optim.imitation_search_rounds = 50 needs optim.imitation_search = true"),
            "{e}"
        );
        let e = check(OptimConfig {
            imitation_targets: ImitationTargets::Actors,
            imitation_search: false,
            imitation_search_rounds: 0,
            ..learner.clone()
        });
        assert_eq!(e, Ok(()), "no rounds, no search: the actors' targets are fine");
        let e = check(OptimConfig {
            imitation_targets: ImitationTargets::Actors,
            ..learner
        })
        .unwrap_err();
        assert!(e.contains("remove optim.imitation_search"), "{e}");
    }

    #[test]
    fn exact_targets_replace_the_decoded_ones_and_stop_where_the_dp_does() {
        let exact = OptimConfig {
            imitation_starts: 2.0,
            imitation_targets: ImitationTargets::Learner,
            imitation_exact: true,
            ..OptimConfig::default()
        };
        assert_eq!(check(exact.clone()), Ok(()));
        assert_eq!(exact.check_pairs(10), Ok(()));
        let e = exact.check_pairs(20).unwrap_err();
        assert!(
            e.contains("optim.imitation_exact = true: the exact DP for n = 20 pairs needs"),
            "{e}"
        );
        assert_eq!(
            OptimConfig::default().check_pairs(20),
            Ok(()),
            "only the exact targets care about size"
        );
        for (field, c) in [
            (
                "imitation_samples",
                OptimConfig {
                    imitation_samples: 16,
                    ..exact.clone()
                },
            ),
            (
                "imitation_search",
                OptimConfig {
                    imitation_search: true,
                    ..exact.clone()
                },
            ),
        ] {
            let e = check(c).unwrap_err();
            assert!(e.contains(&format!("remove optim.{field}")), "{e}");
        }
        let e = check(OptimConfig {
            self_imitation: 0.0,
            imitation_starts: 0.0,
            ..exact.clone()
        })
        .unwrap_err();
        assert!(
            e.contains("optim.imitation_exact = true needs optim.self_imitation"),
            "{e}"
        );
        let e = check(OptimConfig {
            imitation_targets: ImitationTargets::Actors,
            imitation_starts: 0.0,
            ..exact
        })
        .unwrap_err();
        assert!(e.contains("remove optim.imitation_exact"), "{e}");
    }

    #[test]
    fn the_targets_source_reads_from_toml_and_flags_by_name() {
        let c: OptimConfig = toml_like("actors");
        assert_eq!(c.imitation_targets, ImitationTargets::Actors);
        assert_eq!("learner".parse::<ImitationTargets>(), Ok(ImitationTargets::Learner));
        let e = "solver".parse::<ImitationTargets>().unwrap_err();
        assert!(e.contains("expected learner or actors"), "{e}");
    }

    /// `[optim]` with `imitation_targets = who`, through serde as the config file is read.
    fn toml_like(who: &str) -> OptimConfig {
        serde_json::from_value(serde_json::json!({ "imitation_targets": who, "self_imitation": 0.1 })).unwrap()
    }
}
