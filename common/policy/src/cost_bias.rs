//! A decoding-time correction for legs whose cost the policy's points do not
//! show: an instance priced by a travel-time matrix and read through points
//! fitted to it (`learner eval --coords fitted`), or through its own
//! coordinates where the roads disagree with them.
//!
//! The policy chooses each next node from a picture in which a leg's cost is
//! the distance between two points. Where the instance's own cost of the leg
//! from the current node `a` to a candidate `j` is longer than that distance,
//! the picture flatters `j`; where it is shorter, the picture undersells it.
//! The bias moves each step's log-probabilities by the difference, in the
//! model's plane:
//!
//! ```text
//! log pi'(j | a) = log pi(j | a) - beta * (cost(a, j) - |x_a - x_j|) / scale + const
//! ```
//!
//! renormalised over the feasible nodes, where `scale` is the factor that
//! brings the instance's coordinates into the model's unit square
//! ([`crate::features::model_scale`]). On an instance whose costs are its
//! points' Euclidean lengths the difference is zero, so the bias changes
//! nothing there, whatever `beta`.
//!
//! Only the later half of each instance's rollouts is biased
//! ([`biases_rollout`]); the earlier half samples the policy as trained.
//! The bias is a guess (the policy's choice also weighs what comes after the
//! next leg), and a strong one can steer every rollout away from the best
//! tour: on small instances, where 1280 samples of the plain policy find the
//! optimum, biasing all of them lost it. Half and half keeps what the policy
//! finds and adds what the costs suggest; the best of both is kept.

use crate::features::model_scale;
use crate::numerics::scale_and_renormalise;
use problem::instance::{Instance, euclidean};

/// The bias's strength `beta`: finite and >= 0 (0: none).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct CostBias(f32);

impl CostBias {
    /// No bias: the policy's own distribution.
    pub const NONE: CostBias = CostBias(0.0);

    /// `None` unless `beta` is finite and >= 0.
    pub fn new(beta: f32) -> Option<CostBias> {
        (beta.is_finite() && beta >= 0.0).then_some(CostBias(beta))
    }

    pub fn get(self) -> f32 {
        self.0
    }

    /// [2n + 1, 2n + 1] the term each leg a -> j adds to j's log-probability
    /// (row-major), or `None` when it adds nothing anywhere (no bias, or
    /// costs that are the points' lengths).
    pub fn table(self, inst: &Instance) -> Option<Vec<f32>> {
        if self.0 == 0.0 {
            return None;
        }
        let (m, c) = (inst.n_nodes(), inst.coords());
        let per_length = self.0 as f64 / model_scale(inst) as f64;
        let mut t = vec![0f32; m * m];
        for a in 0..m {
            for j in 1..m {
                if a != j {
                    t[a * m + j] = (-per_length * (inst.dist(a, j) - euclidean(c[a], c[j]))) as f32;
                }
            }
        }
        t.iter().any(|&x| x != 0.0).then_some(t)
    }
}

/// Whether rollout `r` of `per_instance` is biased: the later half,
/// `r >= per_instance / 2` (so a single rollout is). POMO's starts cycle
/// through the pickups with `r`, so each half covers every start when
/// there are at least twice as many rollouts as pickups.
#[inline(always)]
pub fn biases_rollout(r: usize, per_instance: usize) -> bool {
    r >= per_instance / 2
}

/// In place: adds `row[j]` to the log-probability of each `feasible` node j
/// and renormalises over them.
#[inline(always)]
pub fn apply(log_probs: &mut [f32], row: &[f32], feasible: &[usize]) {
    for (x, &j) in log_probs.iter_mut().zip(feasible) {
        *x += row[j];
    }
    scale_and_renormalise(log_probs, 1.0);
}

#[cfg(test)]
mod tests {
    use super::*;
    use problem::instance::Costs;
    use std::sync::Arc;

    fn square() -> Instance {
        Instance::new("t", [0.5, 0.5], &[[0.1, 0.2], [0.3, 0.9]], &[[0.9, 0.8], [0.7, 0.1]]).unwrap()
    }

    #[test]
    fn euclidean_costs_and_zero_beta_add_nothing() {
        assert_eq!(CostBias::new(3.0).unwrap().table(&square()), None);
        let priced = square().with_costs(Costs::Matrix(Arc::new(vec![1.0; 25]))).unwrap();
        assert_eq!(CostBias::NONE.table(&priced), None);
    }

    #[test]
    fn a_leg_dearer_than_its_points_loses_probability_and_a_cheaper_one_gains() {
        let inst = square();
        let m = inst.n_nodes();
        // Legs out of node 1: row 1 of the matrix.
        let leg = |j: usize| m + j;
        let mut costs = inst.distance_matrix();
        costs[leg(2)] += 0.5; // 1 -> 2 dearer than it looks
        costs[leg(3)] -= 0.25; // 1 -> 3 cheaper
        let priced = inst.with_costs(Costs::Matrix(Arc::new(costs))).unwrap();
        let t = CostBias::new(2.0).unwrap().table(&priced).expect("a bias");
        assert!((t[leg(2)] + 1.0).abs() < 1e-6, "{}", t[leg(2)]);
        assert!((t[leg(3)] - 0.5).abs() < 1e-6, "{}", t[leg(3)]);
        assert_eq!(t[2 * m + 1], 0.0, "the other direction is priced as it looks");

        let feasible = [2, 3, 4];
        let mut lp = vec![(1f32 / 3.0).ln(); 3];
        apply(&mut lp, &t[m..2 * m], &feasible);
        let p: Vec<f32> = lp.iter().map(|x| x.exp()).collect();
        assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6, "renormalised: {p:?}");
        assert!(p[0] < p[2] && p[2] < p[1], "dearer < as priced < cheaper: {p:?}");
    }

    #[test]
    fn lengths_are_measured_in_the_models_plane() {
        // The same instance scaled by 100 out of the unit square: the bias
        // divides by the scale, so it is the same.
        let small = square();
        let big = Instance::new(
            "t",
            [50.0, 50.0],
            &[[10.0, 20.0], [30.0, 90.0]],
            &[[90.0, 80.0], [70.0, 10.0]],
        )
        .unwrap();
        let m = small.n_nodes();
        let bump = |inst: &Instance, by: f64| {
            let mut c = inst.distance_matrix();
            c[m + 2] += by;
            inst.clone().with_costs(Costs::Matrix(Arc::new(c))).unwrap()
        };
        let beta = CostBias::new(1.0).unwrap();
        let (ts, tb) = (
            beta.table(&bump(&small, 0.1)).unwrap(),
            beta.table(&bump(&big, 10.0)).unwrap(),
        );
        // The big one's extent is 80, not 100: its plane is 100 / 80 times the small one's.
        let want = -0.1 * 100.0 / 80.0;
        assert!((tb[m + 2] - want as f32).abs() < 1e-4, "{} vs {want}", tb[m + 2]);
        assert!((ts[m + 2] + 0.1).abs() < 1e-5, "{}", ts[m + 2]);
    }
}
