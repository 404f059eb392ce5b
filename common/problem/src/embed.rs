//! Coordinates fitted to an instance's own costs, for a policy that reads
//! coordinates on an instance priced by a travel-time matrix: the plane in
//! which Euclidean distances best match the costs, where the file's
//! coordinates may match them poorly (or be absent).
//!
//! Two stages: classical multidimensional scaling gives the best plane in the
//! least-squares sense of squared costs, which the long legs dominate; then
//! weighted stress majorization (SMACOF, weights 1 / cost) moves the points so
//! that the short legs, the ones a good route is made of, are right.

use crate::instance::Instance;

/// Power-iteration rounds per eigenvector; the matrices have 2n + 1 <= a few
/// hundred rows, and the top two eigenvalues of a distance matrix's Gram
/// matrix stand well apart from the rest.
const ROUNDS: usize = 300;

/// [2n + 1] points whose Euclidean distances approximate the instance's costs
/// (made symmetric by [`symmetric_cost`]): classical scaling, then
/// [`refine_by_stress`]. Deterministic; the scale is the costs'.
pub fn fitted_coords(inst: &Instance) -> Vec<[f32; 2]> {
    let m = inst.n_nodes();
    let d: Vec<f64> = (0..m * m).map(|k| symmetric_cost(inst, k / m, k % m)).collect();
    let start = classical_scaling(&d, m);
    refine_by_stress(&d, m, start)
        .into_iter()
        .map(|p| [p[0] as f32, p[1] as f32])
        .collect()
}

/// The cost between `a` and `b` that the plane can show: both directions
/// averaged; the depot's are its legs out, since an open route's legs back
/// cost nothing.
fn symmetric_cost(inst: &Instance, a: usize, b: usize) -> f64 {
    match (a, b) {
        _ if a == b => 0.0,
        (0, x) | (x, 0) => inst.dist(0, x),
        _ => 0.5 * (inst.dist(a, b) + inst.dist(b, a)),
    }
}

/// [m] points from the [m, m] symmetric costs `d` (row-major) by classical
/// scaling: the top two eigenvectors of the double-centred squared costs,
/// scaled by the square roots of their eigenvalues.
fn classical_scaling(d: &[f64], m: usize) -> Vec<[f64; 2]> {
    // B = -1/2 J D^2 J with J = I - 11'/m.
    let mut g: Vec<f64> = d.iter().map(|x| x * x).collect();
    let row: Vec<f64> = (0..m)
        .map(|i| g[i * m..(i + 1) * m].iter().sum::<f64>() / m as f64)
        .collect();
    let all = row.iter().sum::<f64>() / m as f64;
    for i in 0..m {
        for j in 0..m {
            g[i * m + j] = -0.5 * (g[i * m + j] - row[i] - row[j] + all);
        }
    }
    let mut out = vec![[0.0f64; 2]; m];
    for axis in 0..2 {
        // A start with no symmetry of its own, so it is not orthogonal to the answer.
        let mut v: Vec<f64> = (0..m).map(|i| 1.0 + ((i * 7 + axis * 3) % 11) as f64).collect();
        let mut lambda = 0.0;
        for _ in 0..ROUNDS {
            let w: Vec<f64> = (0..m).map(|i| (0..m).map(|j| g[i * m + j] * v[j]).sum()).collect();
            let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm == 0.0 {
                break;
            }
            lambda = norm;
            v = w.iter().map(|x| x / norm).collect();
        }
        for (point, vi) in out.iter_mut().zip(&v) {
            point[axis] = vi * lambda.sqrt();
        }
        // Deflate: the next round finds the next eigenvector.
        for i in 0..m {
            for j in 0..m {
                g[i * m + j] -= lambda * v[i] * v[j];
            }
        }
    }
    out
}

/// Sweeps of [`refine_by_stress`] at most; it stops earlier once a sweep
/// lowers the stress by less than [`STRESS_TOLERANCE`] of itself.
const STRESS_SWEEPS: usize = 500;
const STRESS_TOLERANCE: f64 = 1e-7;

/// Moves `points` to lower the weighted stress sum over pairs of
/// w (|x_a - x_b| - d_ab)^2 with w = 1 / d_ab (pairs at cost 0 left free):
/// each point in turn goes to the minimiser of the stress's majorizer with
/// the others held, which never raises the stress (SMACOF's bound, one
/// point at a time), so the sweeps descend from the classical start.
fn refine_by_stress(d: &[f64], m: usize, mut points: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    let weight = |a: usize, b: usize| stress_weight(d[a * m + b]);
    let mut last = weighted_stress(d, m, &points);
    for _ in 0..STRESS_SWEEPS {
        for a in 0..m {
            let (mut sum, mut total) = ([0.0, 0.0], 0.0);
            for b in 0..m {
                let w = weight(a, b);
                if w == 0.0 {
                    continue;
                }
                let (dx, dy) = (points[a][0] - points[b][0], points[a][1] - points[b][1]);
                let e = dx.hypot(dy);
                // Coincident points: push along no direction, only pull.
                let r = if e > 0.0 { d[a * m + b] / e } else { 0.0 };
                sum[0] += w * (points[b][0] + r * dx);
                sum[1] += w * (points[b][1] + r * dy);
                total += w;
            }
            if total > 0.0 {
                points[a] = [sum[0] / total, sum[1] / total];
            }
        }
        let now = weighted_stress(d, m, &points);
        if last - now <= STRESS_TOLERANCE * last {
            break;
        }
        last = now;
    }
    points
}

/// The weight of a pair at cost `c` in the stress: 1 / c, and 0 (free) for
/// coincident nodes and the diagonal.
fn stress_weight(c: f64) -> f64 {
    if c > 0.0 { 1.0 / c } else { 0.0 }
}

/// The weighted stress of `x` against the [m, m] symmetric costs `d`.
fn weighted_stress(d: &[f64], m: usize, x: &[[f64; 2]]) -> f64 {
    let mut s = 0.0;
    for a in 0..m {
        for b in a + 1..m {
            let e = (x[a][0] - x[b][0]).hypot(x[a][1] - x[b][1]);
            s += stress_weight(d[a * m + b]) * (e - d[a * m + b]).powi(2);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Costs, Route};
    use std::sync::Arc;

    #[test]
    fn planar_costs_are_recovered_up_to_a_rigid_motion() {
        let pts = [[0.0f32, 0.0], [3.0, 0.0], [0.0, 4.0], [3.0, 4.0], [1.0, 2.0]];
        let inst = Instance::new("p", pts[0], &pts[1..3], &pts[3..]).unwrap();
        let fit = fitted_coords(&inst);
        for a in 0..5 {
            for b in 0..5 {
                let e = (fit[a][0] - fit[b][0]).hypot(fit[a][1] - fit[b][1]) as f64;
                assert!(
                    (e - inst.dist(a, b)).abs() < 1e-3,
                    "{a}-{b}: {e} vs {}",
                    inst.dist(a, b)
                );
            }
        }
        // An open route of the same matrix embeds the same way: the legs out of the depot count.
        let m: Vec<f64> = (0..25).map(|k| inst.dist(k / 5, k % 5)).collect();
        let open = inst
            .clone()
            .with_costs(Costs::Matrix(Arc::new(m)))
            .unwrap()
            .with_route(Route::Open);
        let again = fitted_coords(&open);
        let e = (again[0][0] - again[4][0]).hypot(again[0][1] - again[4][1]) as f64;
        assert!((e - inst.dist(0, 4)).abs() < 1e-3);
    }

    /// Travel times that no plane holds (distances scaled leg by leg): the
    /// refinement fits them, weighted to the short legs, clearly better than
    /// the classical start it leaves from.
    #[test]
    fn stress_refinement_fits_non_planar_costs_better_than_classical_scaling() {
        use crate::generator::{Distribution, Generator, ProblemClass};
        let inst = Generator::new(ProblemClass::new(8, Distribution::Uniform), 5).next_instance();
        let m = inst.n_nodes();
        let mut rng = crate::rng::Pcg64::seed(9);
        let mut t = vec![0.0; m * m];
        for a in 0..m {
            for b in a + 1..m {
                let v = inst.dist(a, b) * rng.uniform(0.6, 1.4);
                t[a * m + b] = v;
                t[b * m + a] = v;
            }
        }
        let priced = inst.clone().with_costs(Costs::Matrix(Arc::new(t))).unwrap();
        let d: Vec<f64> = (0..m * m).map(|k| symmetric_cost(&priced, k / m, k % m)).collect();
        let classical = weighted_stress(&d, m, &classical_scaling(&d, m));
        let fit: Vec<[f64; 2]> = fitted_coords(&priced)
            .iter()
            .map(|p| [p[0] as f64, p[1] as f64])
            .collect();
        let refined = weighted_stress(&d, m, &fit);
        assert!(
            refined < 0.8 * classical,
            "stress {refined} against the classical {classical}"
        );
    }
}
